"""The CLI's subcommands, one module per group: each parses its flags (``register``) and calls the library (``cmd_*``),
printing the result; nothing else lives here."""
