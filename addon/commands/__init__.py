"""Command-line commands: each module has ``run(args) -> int``."""
