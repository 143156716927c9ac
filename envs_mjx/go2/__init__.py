"""adahvla-jax: envs_mjx/go2."""
