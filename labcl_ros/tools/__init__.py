"""Command-line tools, one module per executable, each with `main(argv) -> int`."""
