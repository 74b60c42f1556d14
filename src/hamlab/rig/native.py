"""The firmware's portable C core as a native shared library (ctypes).

The emulator runs this exact code, and the tests compare it with the Python codec. The
library is built from ``firmware/`` on first use (``make -C firmware native``, or gcc
directly when make is missing); ``HAMLAB_FIRMWARE_DIR`` points elsewhere if the source
tree is not beside the package.
"""

from __future__ import annotations

import ctypes
import os
import shutil
import subprocess
import threading
from pathlib import Path

from hamlab.errors import HardwareError

N_CHANNELS = 4
_CORE_SOURCES = ("core/crc16.c", "core/cobs.c", "core/protocol.c", "core/core.c", "native/roundtrip.c")
_CFLAGS = ("-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-pedantic", "-fPIC", "-shared")
_LIB_NAME = "libhamlab_fw.so"
_lock = threading.Lock()
_lib: ctypes.CDLL | None = None


def firmware_dir() -> Path:
    """The firmware source tree: ``$HAMLAB_FIRMWARE_DIR``, else the repository's ``firmware/``."""
    env = os.environ.get("HAMLAB_FIRMWARE_DIR")
    path = Path(env) if env else Path(__file__).resolve().parents[3] / "firmware"
    if not (path / "core" / "core.c").is_file():
        raise HardwareError(
            f"firmware sources not found at {path} (expected core/core.c); set HAMLAB_FIRMWARE_DIR "
            "to the repository's firmware/ directory"
        )
    return path


def library_path() -> Path:
    return firmware_dir() / "build" / "native" / _LIB_NAME


def _stale(lib: Path, root: Path) -> bool:
    if not lib.is_file():
        return True
    built = lib.stat().st_mtime
    sources = [*root.glob("core/*.[ch]"), root / "native" / "roundtrip.c"]
    return any(s.stat().st_mtime > built for s in sources)


def build_library(*, force: bool = False) -> Path:
    """Build the native library if missing or older than its sources; return its path."""
    root = firmware_dir()
    lib = library_path()
    if not force and not _stale(lib, root):
        return lib
    if shutil.which("make"):
        cmd = ["make", "-s", "-C", str(root), "native"]
        if force:
            cmd.insert(1, "-B")
    elif shutil.which("gcc"):
        lib.parent.mkdir(parents=True, exist_ok=True)
        cmd = ["gcc", *_CFLAGS, "-o", str(lib), *(str(root / s) for s in _CORE_SOURCES)]
    else:
        raise HardwareError("building the firmware core needs gcc (and preferably make) on PATH")
    proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if proc.returncode != 0 or not lib.is_file():
        raise HardwareError(f"building {lib} failed: {(proc.stderr or proc.stdout).strip()}")
    return lib


def load_library() -> ctypes.CDLL:
    """The loaded library (built first if needed), with its signatures declared."""
    global _lib
    with _lock:
        if _lib is None:
            lib = ctypes.CDLL(str(build_library()))
            u8p = ctypes.POINTER(ctypes.c_uint8)
            lib.core_sizeof.restype = ctypes.c_size_t
            lib.core_sizeof.argtypes = []
            lib.core_init.restype = None
            lib.core_init.argtypes = [ctypes.c_void_p, ctypes.c_uint8, ctypes.c_uint16]
            lib.core_rx.restype = None
            lib.core_rx.argtypes = [ctypes.c_void_p, u8p, ctypes.c_size_t, ctypes.c_uint32]
            lib.core_tick.restype = ctypes.c_int16
            lib.core_tick.argtypes = [
                ctypes.c_void_p,
                ctypes.c_uint32,
                ctypes.POINTER(ctypes.c_uint16),
                ctypes.c_uint8,
            ]
            lib.core_tx_take.restype = ctypes.c_size_t
            lib.core_tx_take.argtypes = [ctypes.c_void_p, u8p, ctypes.c_size_t]
            for name, res in (
                ("core_period_us", ctypes.c_uint32),
                ("core_channel_mask", ctypes.c_uint8),
                ("core_output", ctypes.c_int16),
                ("core_status", ctypes.c_uint16),
                ("core_faults", ctypes.c_uint16),
                ("core_tx_pending", ctypes.c_size_t),
            ):
                fn = getattr(lib, name)
                fn.restype = res
                fn.argtypes = [ctypes.c_void_p]
            lib.proto_crc16.restype = ctypes.c_uint16
            lib.proto_crc16.argtypes = [u8p, ctypes.c_size_t]
            lib.proto_roundtrip.restype = ctypes.c_long
            lib.proto_roundtrip.argtypes = [u8p, ctypes.c_size_t, u8p, ctypes.c_size_t]
            _lib = lib
        return _lib


def _u8(data: bytes) -> ctypes.Array[ctypes.c_uint8]:
    return (ctypes.c_uint8 * max(1, len(data))).from_buffer_copy(data or b"\x00")


class NativeCore:
    """One device core (``core_t``) in native memory, driven from Python.

    The caller is the hardware layer: it feeds received bytes, calls :meth:`tick` once
    per sample with ADC counts and switch inputs, applies the returned output and sends
    what :meth:`take_tx` returns. Not thread-safe: one thread owns it.
    """

    def __init__(self, board: int, boot_faults: int = 0) -> None:
        self._lib = load_library()
        self._mem = ctypes.create_string_buffer(int(self._lib.core_sizeof()))
        self._ptr = ctypes.cast(self._mem, ctypes.c_void_p)
        self._adc = (ctypes.c_uint16 * N_CHANNELS)()
        self._tx = (ctypes.c_uint8 * 512)()
        self._lib.core_init(self._ptr, board, boot_faults)

    def rx(self, data: bytes, now_us: int) -> None:
        if data:
            self._lib.core_rx(self._ptr, _u8(data), len(data), now_us & 0xFFFFFFFF)

    def tick(self, now_us: int, adc: tuple[int, int, int, int], inputs: int = 0) -> int:
        for i, v in enumerate(adc):
            self._adc[i] = max(0, min(0xFFFF, int(v)))
        return int(self._lib.core_tick(self._ptr, now_us & 0xFFFFFFFF, self._adc, inputs & 0xFF))

    def take_tx(self) -> bytes:
        n = int(self._lib.core_tx_take(self._ptr, self._tx, len(self._tx)))
        return bytes(self._tx[:n])

    @property
    def period_us(self) -> int:
        return int(self._lib.core_period_us(self._ptr))

    @property
    def output(self) -> int:
        return int(self._lib.core_output(self._ptr))

    @property
    def status(self) -> int:
        return int(self._lib.core_status(self._ptr))

    @property
    def faults(self) -> int:
        return int(self._lib.core_faults(self._ptr))


def c_crc16(data: bytes) -> int:
    """The C core's CRC-16 of ``data``."""
    return int(load_library().proto_crc16(_u8(data), len(data)))


def c_roundtrip(frame: bytes) -> bytes | int:
    """Decode one wire frame (delimiter optional) into the C structs and encode it again.

    Returns the re-encoded frame with its delimiter, or the C error code: -1 malformed
    COBS, -2 bad payload length, -3 CRC mismatch, -4 unknown type, -5 wrong body length.
    """
    body = frame[:-1] if frame.endswith(b"\x00") else frame
    out = (ctypes.c_uint8 * 128)()
    n = int(load_library().proto_roundtrip(_u8(body), len(body), out, len(out)))
    return bytes(out[:n]) if n > 0 else n
