"""The `smoke-video` command line: one module per subcommand."""
