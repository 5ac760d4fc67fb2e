"""Input modes and their channel counts: the one table the data pipeline and the models share,
so a model and its inputs cannot disagree. Channel order depth, R, G, B (rgbd)."""
from __future__ import annotations

INPUT_MODES: dict[str, int] = {"d": 1, "rgb": 3, "rgbd": 4}
