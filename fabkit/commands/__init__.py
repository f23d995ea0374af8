"""One module per ``fabkit`` subcommand; each exposes ``register(subparsers)``.

``register`` adds its parser and sets ``func=run`` with ``run(args) -> int``.
"""
