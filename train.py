"""`python train.py ...` from a checkout: the same program as `deepnoma-train`."""

from deepnoma.commands.train import cli

if __name__ == "__main__":
    cli()
