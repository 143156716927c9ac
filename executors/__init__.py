"""adahvla-jax: executors."""
