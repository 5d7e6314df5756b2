"""How the report names the DOFs and their directions (the page's words)."""

from __future__ import annotations

DOF_TITLES = {
    "thumb_flex": ("Thumb flexion", "flexion", "extension"),
    "thumb_abd": ("Thumb abduction", "abduction", "adduction"),
    "index_flex": ("Index flexion", "flexion", "extension"),
    "middle_flex": ("Middle flexion", "flexion", "extension"),
    "wrist_flex": ("Wrist flexion", "flexion", "extension"),
    "wrist_pron": ("Wrist pronation", "pronation", "supination"),
}


def dof_title(name: str) -> tuple[str, str, str]:
    """(title, positive direction, negative direction) of a DOF."""
    return DOF_TITLES.get(name, (name, "+", "−"))
