"""Discrete-time SMC controller node (``dsmc_controller``)."""

from servo_control.nodes.base import controller_main


def main(args: list[str] | None = None) -> int:
    """Console script ``dsmc_controller``."""
    return controller_main("dsmc", args)


if __name__ == "__main__":
    raise SystemExit(main())
