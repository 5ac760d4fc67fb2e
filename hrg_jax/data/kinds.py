"""What each dataset kind takes: its ``--split`` values (and what ``auto`` means) and its
input modes (docs/DATA.md)."""
from __future__ import annotations

# The first split is the dataset's default. Jacquard and the built-in data have one fixed
# 90/10 split by object folder and take none of these.
SPLITS: dict[str, tuple[str, ...]] = {
    "cornell": ("image", "object"),        # 5 folds, seeded: shuffled images or whole objects
    # blocks of consecutive image ids: 90/10, 5 folds of all, or 5 folds of the 90 (recipe choice)
    "cornell_crops": ("fixed", "image", "cv"),
}
RGB_ONLY: frozenset[str] = frozenset({"cornell_crops"})  # no depth images in the dataset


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


def check_input_mode(kind: str, input_mode: str) -> None:
    """A clear error when a dataset lacks the channels an input mode reads."""
    if kind in RGB_ONLY and input_mode != "rgb":
        raise ValueError(f"--dataset {kind} holds RGB images only: use --input rgb (got {input_mode!r})")
