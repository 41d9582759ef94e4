"""``python -m ddhrl.eval``: the design card's name for the evaluation command,
``ddhrl.cli.eval``. Importing this module does nothing."""

if __name__ == "__main__":  # before the heavy imports: an interrupt while they load is one line
    from ddhrl.cli.interrupts import quiet_until_ready

    quiet_until_ready("eval")

    import sys

    from ddhrl.cli.eval import main

    sys.exit(main())
