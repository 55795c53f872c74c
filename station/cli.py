"""`botanybot` command line (placeholder until the CLI is wired)."""
def main(argv=None):
    raise SystemExit("botanybot: CLI not built yet")
