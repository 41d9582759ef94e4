"""``python -m ddhrl.export``: the issue's name for the export command, ``ddhrl.cli.export``.
Importing this module does nothing."""

if __name__ == "__main__":  # before the heavy imports: an interrupt while they load is one line
    from ddhrl.cli.interrupts import quiet_until_ready

    quiet_until_ready("export")

    import sys

    from ddhrl.cli.export import main

    sys.exit(main())
