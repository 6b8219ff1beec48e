"""Command-line scripts (run as ``python scripts/NAME.py``); ``scripts._cli`` holds their shared argument checks."""
