"""Sub-commands of ``servo-sil``: each has ``add_arguments(parser)`` and ``run(args) -> int``."""
