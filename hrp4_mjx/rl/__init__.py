"""The RL environment and its training: env, state, observation, terminations, rewards,
curriculum, displacement, policy, PPO training. Imports control, never harness.
"""
