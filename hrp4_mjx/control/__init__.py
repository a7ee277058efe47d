"""The controller: robot models, plans, swing, estimator, kinematics, the QP solvers, IS-
MPC, whole-body ID, disturbances, residual observer. No brax, no jit.
"""
