"""The real viewer opens a demo recording and draws something (needs Xvfb; skipped without).

Install the virtual display with ``apt-get install -y xvfb xauth mesa-vulkan-drivers``;
rerun then renders on llvmpipe's software Vulkan.
"""

from __future__ import annotations

import shutil
import subprocess
import sys

import numpy as np
import pytest

pytest.importorskip("rerun")
cv2 = pytest.importorskip("cv2")

SCREEN = "-screen 0 5200x3400x24"
"""A virtual screen much larger than the window, so the pointer (at its centre) is outside
the window and no hover tooltip covers the views."""


def screenshot(rrd, png, *, size: str = "1280x800", timeout: float = 180.0) -> None:
    """Open `rrd` in the rerun viewer under Xvfb and save a screenshot to `png`."""
    subprocess.run(
        [
            "xvfb-run",
            "-a",
            "-s",
            SCREEN,
            sys.executable,
            "-m",
            "rerun",
            str(rrd),
            "--screenshot-to",
            str(png),
            "--window-size",
            size,
        ],
        capture_output=True,
        text=True,
        timeout=timeout,
        check=True,
    )


@pytest.mark.skipif(
    shutil.which("xvfb-run") is None,
    reason="Xvfb is absent (apt-get install -y xvfb xauth mesa-vulkan-drivers)",
)
def test_viewer_draws_the_demo(tmp_path):
    rrd = tmp_path / "demo.rrd"
    subprocess.run(
        [
            sys.executable,
            "-m",
            "tvflow",
            "demo",
            "grid3x3-approach",
            "--tiny",
            "--no-png",
            "--rrd",
            str(rrd),
        ],
        capture_output=True,
        text=True,
        timeout=300,
        check=True,
    )
    png = tmp_path / "shot.png"
    screenshot(rrd, png)
    img = cv2.imread(str(png), cv2.IMREAD_COLOR)
    assert img is not None and img.shape[0] >= 400 and img.shape[1] >= 600
    assert float(img.std()) > 5.0, "the screenshot is blank"
    # Coloured marks (particles, series lines) on the dark background, not just grey UI.
    hsv = cv2.cvtColor(img, cv2.COLOR_BGR2HSV)
    vivid = (hsv[..., 1] > 120) & (hsv[..., 2] > 120)
    assert int(vivid.sum()) > 500, f"only {int(vivid.sum())} coloured pixels"
    left = vivid[:, : img.shape[1] // 2]
    assert int(left.sum()) > 50, "nothing coloured in the sample view"
    assert len(np.unique(img.reshape(-1, 3), axis=0)) > 100
