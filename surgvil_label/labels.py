"""The values of an episode's label masks (`masks/NNNNNN.png`, 8-bit; DESIGN.md "Files"), and the note
a segmented mask folder carries."""

import json
import shutil
from pathlib import Path

from surgvil_label.files import write_json

BACKGROUND = 0
TOOL = 1  # 255 is read as tool too
NEEDLE = 2
# Another instrument, not the one fitted (written by the instances stage): its pixels may hide
# the fitted one, so the fit counts them neither for nor against a pose.
OTHER_INSTRUMENT = 3
TOOL_VALUES = (TOOL, 255)

# Written beside the PNGs by `segment`: the segmenter that made them and how far its tool
# masks' edges sit outside the tool's (`SegmenterConfig.tool_edge_px`), which the fit takes back.
SEGMENTER_NOTE = "segmenter.json"


def segmenter_note(masks: str | Path) -> dict | None:
    """A mask folder's note, {"checkpoint", "tool_edge_px"}, where a segmenter made its masks; else None."""
    note = Path(masks) / SEGMENTER_NOTE
    if not note.exists():
        return None
    try:
        document = json.loads(note.read_text())
        return {"checkpoint": str(document.get("checkpoint", "")), "tool_edge_px": float(document["tool_edge_px"])}
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as e:
        raise ValueError(f"{note}: unreadable ({e}); delete it if these masks were not made by `segment`") from None


def write_segmenter_note(masks: str | Path, checkpoint: str, tool_edge_px: float) -> None:
    """Writes the note of a folder of masks a segmenter made (read back by `segmenter_note`)."""
    write_json(Path(masks) / SEGMENTER_NOTE, {"checkpoint": checkpoint, "tool_edge_px": float(tool_edge_px)})


def copy_segmenter_note(source: str | Path, destination: str | Path) -> None:
    """Copies a mask folder's note to a folder of the same masks, where it has one."""
    if (Path(source) / SEGMENTER_NOTE).exists():
        shutil.copyfile(Path(source) / SEGMENTER_NOTE, Path(destination) / SEGMENTER_NOTE)
