"""The argument parsing of `gap collect`, `gap train`, `gap eval` and `gap video`: each
module has ``configure_parser(parser)`` and ``run(args) -> int`` over the library below."""
