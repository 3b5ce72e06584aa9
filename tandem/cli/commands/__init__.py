"""One module per `tandem` subcommand."""
