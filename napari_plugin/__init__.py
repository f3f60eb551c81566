"""The napari plugin (`pip install 'tvflow[napari]'`, `tvflow napari`): a dock widget that
runs the closed loop on a rig or the simulated microscope and shows it live, with the
targets in an editable Points layer.

It sits at the top of the house, like cli/: it wires the library (`tvflow run`'s loop,
`Runner.set_targets`, `pause`, `cancel`) to napari layers and Qt buttons, and has no loop
logic of its own. napari and Qt are imported only when the widget is built.
"""

from __future__ import annotations

from typing import Any

__all__ = ["LoopWidget"]


def __getattr__(name: str) -> Any:
    if name == "LoopWidget":
        from ._widget import LoopWidget

        return LoopWidget
    raise AttributeError(f"module 'tvflow.napari' has no attribute {name!r}")
