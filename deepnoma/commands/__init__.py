"""The command-line programs: ``train``, ``evaluate`` and ``reproduce`` (also ``deepnoma-*``)."""

__all__: list[str] = []  # the modules of the package are its public parts
