from ar_relight.cli import entry

raise SystemExit(entry())
