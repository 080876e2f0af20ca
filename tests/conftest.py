import os

import jax

# Identical programs (the CLI smoke run, its resume, the trainer tests) compile once per test session: the
# persistent cache serves the repeats. Compilation dominates this suite on a 2-core CPU.
jax.config.update(
    "jax_compilation_cache_dir", os.environ.get("SSPDQN_TEST_JAX_CACHE", "/tmp/sspdqn-jax-test-cache")
)
jax.config.update("jax_persistent_cache_min_entry_size_bytes", -1)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
