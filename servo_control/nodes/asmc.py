"""Adaptive SMC controller node (``asmc_controller``)."""

from servo_control.nodes.base import controller_main


def main(args: list[str] | None = None) -> int:
    """Console script ``asmc_controller``."""
    return controller_main("asmc", args)


if __name__ == "__main__":
    raise SystemExit(main())
