"""The `python -m core` commands, one module each; cli.py dispatches."""
