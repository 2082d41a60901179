"""``loader-agent`` command line: one module per subcommand."""
