"""What `serve` and `run` share for safety: the shared token and the safe field.

The command line resolves them once: the token from `--token`, `--token-file` or
`[hardware.labview] token` / `token_file`; the safe field from `[hardware] safe_field`
(else the calibration's field, else ±`COORDINATE_LIMIT_UM`), and it narrows the
controller's window so that every candidate path it samples lies inside the safe field.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path


def read_token_file(path: str) -> str:
    """The first line of a token file, stripped; ValueError if missing or empty."""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as exc:
        raise ValueError(f"cannot read the token file {path!r}: {exc.strerror or exc}") from None
    lines = text.strip().splitlines()
    token = lines[0].strip() if lines else ""
    if not token:
        raise ValueError(f"the token file {path!r} is empty")
    return token


def resolve_token(*, token: str | None, token_file: str | None, labview=None) -> str | None:
    """The shared token: the flags win over the config's `[hardware.labview]` table."""
    if token is not None and token_file is not None:
        raise ValueError("give --token or --token-file, not both")
    if token is not None:
        if not token.strip():
            raise ValueError("--token must not be empty")
        return token.strip()
    if token_file is not None:
        return read_token_file(token_file)
    if labview is not None:
        if labview.token is not None and labview.token_file is not None:
            raise ValueError("hardware.labview: give token or token_file, not both")
        if labview.token is not None:
            if not labview.token.strip():
                raise ValueError("hardware.labview.token must not be empty")
            return labview.token.strip()
        if labview.token_file is not None:
            return read_token_file(labview.token_file)
    return None


def safe_field_for(hw, *, calibration=None):
    """The `SafeField` that binds a command: `[hardware] safe_field`, else the
    calibration's field, else ±`COORDINATE_LIMIT_UM`."""
    from tvflow.hardware import SafeField

    if hw is not None and hw.safe_field is not None:
        return SafeField.of(hw.safe_field, "hardware.safe_field")
    if calibration is not None:
        return SafeField.inside_calibration(calibration)
    return SafeField.limit()


def within_safe_field(scenario, safe_field):
    """`scenario` with its controller window cut to where a path stays inside the field.

    Raises ValueError (naming both) when they leave no room for one scan path.
    """
    window = safe_field.clip_window(scenario.controller.window, scenario.flow.half_length)
    if window == tuple(scenario.controller.window):
        return scenario
    return replace(scenario, controller=replace(scenario.controller, window=window))
