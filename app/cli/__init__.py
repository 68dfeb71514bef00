"""qstore, the command line: its parser and commands, and what it prints for a person."""
