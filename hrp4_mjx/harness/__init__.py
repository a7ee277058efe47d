"""What runs the library: walks, benchmarks, evaluation, scenarios, oracle, rendering,
plots. The only place that calls jax.jit.
"""
