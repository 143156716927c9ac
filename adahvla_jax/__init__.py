"""adahvla-jax: adahvla_jax."""
