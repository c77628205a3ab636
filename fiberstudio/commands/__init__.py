"""Subcommands of the ``fiberstudio`` CLI; each module has ``register(subparsers)`` and ``run(args)``."""
