"""The ``hamlab`` command group and its entry point.

Every user error (bad flag, bad preset field, bad data file) ends as one line on stderr,
``hamlab: error: ...``, and a non-zero exit: 2 for usage errors, 1 for the rest.
"""

from __future__ import annotations

import sys

import click

from hamlab.errors import HamlabError


@click.group(context_settings={"help_option_names": ["-h", "--help"], "max_content_width": 100})
@click.version_option(package_name="hamlab")
def cli() -> None:
    """hamlab: hydraulic artificial muscles in antagonistic pairs.

    Models, fast closed-loop simulation and control of the OHAM elbow rig of the thesis.
    """


def main(argv: list[str] | None = None) -> int:
    """Entry point: run the CLI, turning every user error into one line on stderr."""
    try:
        cli.main(args=argv, prog_name="hamlab", standalone_mode=False)
    except click.exceptions.Exit as exc:
        return int(exc.exit_code)
    except click.exceptions.Abort:
        click.echo("hamlab: aborted", err=True)
        return 130
    except click.ClickException as exc:
        click.echo(f"hamlab: error: {exc.format_message()}", err=True)
        return exc.exit_code
    except HamlabError as exc:
        click.echo(f"hamlab: error: {exc}", err=True)
        return 1
    except BrokenPipeError:  # pragma: no cover - e.g. piping into `head`
        return 0
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
