"""Sub-commands of the ``helpcue`` console script, one module each.

Each module exposes ``add_parser(subparsers)``, which adds its sub-parser and sets
``func`` (a callable taking the parsed ``argparse.Namespace`` and returning an exit code).
"""
