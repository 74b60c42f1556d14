"""``hamlab rig``: the microcontroller backend's tools (``hamlab rig emulate``)."""

from __future__ import annotations

import signal
import time

import click

from hamlab.cli._common import PRESET_OPTION


@click.group()
def rig() -> None:
    """The rig's microcontroller: firmware emulator."""


@rig.command()
@PRESET_OPTION
@click.option("--print-port", is_flag=True, help="Print only the pty path (for scripts), then run.")
def emulate(preset: str, print_port: bool) -> None:
    """Run the firmware core on a simulated rig behind a pseudo-terminal until Ctrl-C.

    Open the printed path as the board's serial port (115200 baud is accepted and
    ignored). The plant is the rig twin of PRESET, advancing in real time.
    """
    from hamlab.params.presets import load_preset
    from hamlab.rig.emulator import Emulator

    params = load_preset(preset)
    # SIGTERM ends the run like Ctrl-C. (Not an Event set from the handler: Event.set()
    # in a signal handler can deadlock against the main thread's own Event.wait().)
    previous = signal.signal(signal.SIGTERM, signal.default_int_handler)
    try:
        with Emulator(params) as emu:
            if print_port:
                click.echo(emu.port)
            else:
                click.echo(f"hamlab rig emulator (preset {preset}) on {emu.port}; Ctrl-C to stop")
            while True:
                time.sleep(0.2)
                emu.snapshot()  # surfaces a failure of the device thread as an error
    except KeyboardInterrupt:
        pass
    finally:
        signal.signal(signal.SIGTERM, previous)
