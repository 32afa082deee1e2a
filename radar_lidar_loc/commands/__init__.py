"""One module per `rll` subcommand: `add_arguments(parser)` and `run(args) -> int`."""
