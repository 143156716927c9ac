"""``python -m adahvla_jax.adapt``: the launcher for the adaptation loop in the top-level ``adapt``
package. The one place where ``adahvla_jax`` names ``adapt``: a command-line entry point, imported
only when run, never by library code (adapt builds on adahvla_jax, not the reverse)."""

import sys

if __name__ == "__main__":
    from adapt.cli import main
    sys.exit(main())
