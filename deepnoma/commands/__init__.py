"""The command-line programs: ``train``, ``evaluate`` and ``reproduce`` (also ``deepnoma-*``)."""
