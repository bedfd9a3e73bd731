"""`python evaluate.py ...` from a checkout: the same program as `deepnoma-evaluate`."""

from deepnoma.commands.evaluate import cli

if __name__ == "__main__":
    cli()
