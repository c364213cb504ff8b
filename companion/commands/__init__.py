"""The `companion` subcommands by topic: each module holds its subcommands' parsers (`add_*`, wired into the
command line by companion.cli) and the functions they run."""
