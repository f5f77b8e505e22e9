"""Command-line tools, one module per command (a console script or `python -m`), each with
`main(argv) -> int`."""
