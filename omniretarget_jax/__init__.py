"""omniretarget-jax: interaction-preserving humanoid motion retargeting in JAX."""
