"""System programs some tests drive for real (Xvfb, Chromium): required where CI=1 is set
(.ci/run installs them), skipped with the command that installs them elsewhere."""

import os
import shutil
import struct
import subprocess
from pathlib import Path

import numpy as np
import pytest


def need(program: str, package: str) -> str:
    """Path of `program`, or skip (fail under CI=1) saying which Debian package has it."""
    path = shutil.which(program)
    if path:
        return path
    message = f"{program} not found (Debian: apt-get install -y {package})"
    if os.environ.get("CI"):
        pytest.fail(f"{message}; CI runs need it, .ci/run installs it")
    pytest.skip(message)


class VirtualScreen:
    """An Xvfb server on a free display number whose screen is a file (-fbdir), so a test
    can read what is on the screen without any other X tool."""

    def __init__(self, folder: Path, width: int = 1280, height: int = 720) -> None:
        xvfb = need("Xvfb", "xvfb")
        read, write = os.pipe()
        self.folder = folder
        screen = ["-screen", "0", f"{width}x{height}x24", "-fbdir", str(folder)]
        self.proc = subprocess.Popen(
            [xvfb, "-displayfd", str(write), *screen, "-nolisten", "tcp", "-noreset"],
            pass_fds=(write,),
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
        )
        os.close(write)
        with os.fdopen(read) as ready:  # Xvfb writes its display number once it serves
            number = ready.readline().strip()
        if not number:
            err = self.proc.communicate(timeout=10)[1].decode(errors="replace")
            raise RuntimeError(f"Xvfb did not start: {err.strip()[-300:]}")
        self.display = f":{number}"

    def screenshot(self) -> np.ndarray:
        """The screen as (height, width, 3) uint8 RGB, read from Xvfb's XWD frame buffer."""
        data = (self.folder / "Xvfb_screen0").read_bytes()
        fields = struct.unpack(">25I", data[:100])
        header, width, height = fields[0], fields[4], fields[5]
        bits, line, ncolors = fields[11], fields[12], fields[19]
        assert bits == 32 and fields[7] == 0, "expected 32-bit little-endian pixels"
        start = header + 12 * ncolors
        pixels = np.frombuffer(data, np.uint8, count=line * height, offset=start)
        return pixels.reshape(height, line)[:, : 4 * width].reshape(height, width, 4)[..., 2::-1]

    def close(self) -> None:
        self.proc.terminate()
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
