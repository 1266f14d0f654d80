"""Classical SMC controller node (``smc_controller``)."""

from servo_control.nodes.base import controller_main


def main(args: list[str] | None = None) -> int:
    """Console script ``smc_controller``."""
    return controller_main("smc", args)


if __name__ == "__main__":
    raise SystemExit(main())
