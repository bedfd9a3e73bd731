"""`python reproduce.py ...` from a checkout: the same program as `deepnoma-reproduce`."""

from deepnoma.commands.reproduce import cli

if __name__ == "__main__":
    cli()
