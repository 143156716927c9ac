"""adahvla-jax: harness/reasoners."""
