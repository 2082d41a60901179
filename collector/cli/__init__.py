"""``fleet-collector``: the office side's command line, one module per command."""
