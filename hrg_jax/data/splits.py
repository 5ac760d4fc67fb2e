"""Which ``--split`` each dataset takes, and what ``auto`` means for it (docs/DATA.md)."""
from __future__ import annotations

# The first split is the dataset's default. Jacquard and the built-in data have one fixed
# 90/10 split by object folder and take none of these.
SPLITS: dict[str, tuple[str, ...]] = {
    "cornell": ("image", "object"),        # 5 folds, seeded: shuffled images or whole objects
    "cornell_crops": ("fixed", "image"),   # blocks of consecutive image ids: 90/10, or 5 folds
}


def resolve_split(kind: str, split: str) -> str:
    """The split a dataset uses for ``--split`` (``auto``: its default); a clear error if it has none such."""
    allowed = SPLITS.get(kind)
    if allowed is None:
        return split
    if split == "auto":
        return allowed[0]
    if split not in allowed:
        raise ValueError(f"--dataset {kind} takes --split {' or '.join(allowed)} (or auto), got {split!r}")
    return split
