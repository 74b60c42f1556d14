"""The protocols a panel offers: names, never paths.

``POST /api/start`` with ``reference.kind = "protocol"`` names one of a fixed set made
when the panel starts: the protocols shipped with hamlab, and the ``*.toml`` files of a
directory the operator names (``hamlab panel --protocols DIR``), each loaded and checked
then. A request's name is only looked up in that set: it never becomes a path, so a reply
cannot tell whether some file exists or what it holds.
"""

from __future__ import annotations

import re
from pathlib import Path

from hamlab.errors import ConfigError
from hamlab.experiments.protocols import Protocol, available_protocols, load_protocol

#: A protocol's name (the rule of :mod:`hamlab.experiments.protocols`: it names run folders).
_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._+-]{0,63}")


class ProtocolSet:
    """The shipped protocols and those of ``directory`` (loaded now), looked up by name."""

    def __init__(self, directory: str | Path | None = None) -> None:
        self.shipped = tuple(available_protocols())
        self._shipped = {name: load_protocol(name) for name in self.shipped}  # never read as paths
        self._own: dict[str, Protocol] = {}
        self.directory = None if directory is None else Path(directory)
        if self.directory is not None:
            if not self.directory.is_dir():
                raise ConfigError(f"--protocols {self.directory}: not a directory")
            for path in sorted(self.directory.glob("*.toml")):
                name = path.stem
                if not _NAME.fullmatch(name):
                    raise ConfigError(
                        f"--protocols {path}: the file's name {name!r} is not a protocol name "
                        "(1 to 64 letters, digits, '.', '_', '+' or '-')"
                    )
                if name in self.shipped:
                    raise ConfigError(
                        f"--protocols {path}: {name!r} is the name of a shipped protocol; rename the file"
                    )
                self._own[name] = load_protocol(path)  # a bad file fails here, before serving

    def names(self, *, single_run: bool = True) -> list[str]:
        """Every name offered (``single_run``: only those with one run, what the panel runs)."""
        every = {**self._shipped, **self._own}
        return sorted(n for n, p in every.items() if not single_run or len(p.runs()) == 1)

    def get(self, name: object) -> Protocol:
        """The protocol called ``name``; a :class:`ConfigError` for anything else."""
        if isinstance(name, str) and name in self._own:
            return self._own[name]
        if isinstance(name, str) and name in self._shipped:
            return self._shipped[name]
        shown = repr(name) if len(repr(name)) <= 40 else repr(name)[:39] + "…"
        raise ConfigError(
            f"reference.name = {shown}: not a protocol this panel offers "
            f"(one of: {', '.join(self.names())}; `hamlab panel --protocols DIR` adds a folder's)"
        )
