"""adahvla-jax: envs_mjx."""
