"""adahvla-jax: adapt."""
