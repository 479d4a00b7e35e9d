"""The subcommands of ``polish-dist``, one module each (or one per family of benchmarks): each
defines its ``cmd_*`` functions and a ``register`` that adds its parser, with its own flags
declared through ``flags.py``."""
