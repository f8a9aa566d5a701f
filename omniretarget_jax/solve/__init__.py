"""The device solver: per-frame Gauss-Newton step, lax.scan over frames, vmap over clips."""
