"""The result viewer: a page per session that opens from a USB stick by double-click.

`maps` turns result arrays into small pictures (pure functions), `page` gathers a session's
results, frames, calibration and metadata into `results/viewer/` (index.html, the static
script and style, and a generated data.js carrying every picture as a data URI: a page opened
from file:// may not read the pixels of sibling image files), `tiles` the full-resolution
tiles the page loads as one zooms in, `collection` writes the stick's index of every exported
session.
"""
