"""Labels of clips (the action they show), for evaluation and display.

Two sources (METHOD.md §6): a regular expression on the file name whose first group is
the label, or a ``.json`` sidecar ``{"content": i, ...}`` whose number indexes the lines of
a ``cfg/content_label.txt`` in the library (the Bandai-Namco layout).
"""

from __future__ import annotations

import json
import os
import re

__all__ = ["DEFAULT_LABEL_REGEX", "label_from_name", "sidecar_label", "style_labels", "ContentLabels"]

#: ``dataset-2_wave-right-hand_normal_001.bvh`` -> ``wave-right-hand``; ``walk_fast-large.bvh`` -> ``walk``.
DEFAULT_LABEL_REGEX = r"^(?:dataset-\d+_)?([^_]+)_"


def label_from_name(relpath: str, regex: str | re.Pattern = DEFAULT_LABEL_REGEX) -> str:
    """The first group of ``regex`` searched in the file name, or '' if it does not match."""
    pattern = re.compile(regex) if isinstance(regex, str) else regex
    name = os.path.basename(relpath)
    m = pattern.search(name)
    if not m:
        return ""
    return m.group(1) if m.groups() else m.group(0)


class ContentLabels:
    """Reads ``cfg/content_label.txt`` files once per folder and maps sidecar numbers to labels.

    The file is looked for in the clip's folder and each folder above it up to the library's
    own, and in the one above that (the Bandai-Namco layout's ``cfg/`` beside ``data/``).
    With ``field="style"`` (and ``keys=("style",)``) it reads the styles instead, from
    ``cfg/style_label.txt``; a style number with no name there is ``style <number>``.
    """

    def __init__(self, root: str, field: str = "content", keys=("label", "action")):
        self.root = os.path.abspath(root)
        self._tables: dict[str, list[str] | None] = {}
        self.field = field
        self.keys = keys

    def _table_for(self, folder: str) -> list[str] | None:
        folder = os.path.abspath(folder)
        probe = folder
        while True:
            if probe in self._tables:
                table = self._tables[probe]
                if table is not None:
                    return table
            else:
                p = os.path.join(probe, "cfg", f"{self.field}_label.txt")
                table = None
                if os.path.isfile(p):
                    with open(p, encoding="utf-8", errors="replace") as fh:
                        table = [re.sub(r"^dataset-\d+_", "", ln.strip()) for ln in fh]
                self._tables[probe] = table
                if table is not None:
                    return table
            # Up to the library's own folder, and the one above it: a library opened at the
            # Bandai-Namco layout's data/ folder has its cfg/ beside it.
            parent = os.path.dirname(self.root)
            if probe == parent or os.path.dirname(probe) == probe or not (probe + os.sep).startswith(parent + os.sep):
                return None
            probe = os.path.dirname(probe)

    def label(self, clip_path: str) -> str:
        """The sidecar label of a clip, or '' when it has none."""
        side = os.path.splitext(clip_path)[0] + ".json"
        try:
            with open(side, encoding="utf-8") as fh:
                data = json.load(fh)
        except (OSError, ValueError):
            return ""
        if not isinstance(data, dict):
            return ""
        for key in self.keys:
            if isinstance(data.get(key), str):
                return data[key]
        content = data.get(self.field)
        if isinstance(content, int) and not isinstance(content, bool):
            table = self._table_for(os.path.dirname(clip_path))
            if table and 0 <= content < len(table):
                return table[content]
            if self.field == "style":  # (no names for the numbers: the number tells the styles apart)
                return f"style {content}"
        return ""


def sidecar_label(clip_path: str, root: str | None = None) -> str:
    return ContentLabels(root or os.path.dirname(clip_path)).label(clip_path)


def style_labels(root: str, relpaths) -> list[str]:
    """The sidecar style of each clip (``{"style": i}`` into ``cfg/style_label.txt``, or a
    ``"style"`` string), '' where there is none."""
    styles = ContentLabels(root, field="style", keys=("style",))
    return [styles.label(os.path.join(root, *p.split("/"))) for p in relpaths]
