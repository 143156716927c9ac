"""``python -m adahvla_jax.evaluate``: the command line (adahvla_jax.cli) over this library."""

import sys

from adahvla_jax.cli import main

sys.exit(main())
