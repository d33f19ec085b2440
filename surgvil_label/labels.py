"""The values of an episode's label masks (`masks/NNNNNN.png`, 8-bit; DESIGN.md "Files")."""

BACKGROUND = 0
TOOL = 1  # 255 is read as tool too
NEEDLE = 2
# Another instrument, not the one fitted (written by the instances stage): its pixels may hide
# the fitted one, so the fit counts them neither for nor against a pose.
OTHER_INSTRUMENT = 3
TOOL_VALUES = (TOOL, 255)
