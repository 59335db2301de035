"""The `ilflow` command tree (Typer). Thin: parse, call one library function, print."""
