"""`lasp view`: look at a run — a Rerun recording and a bird's-eye-view video of what was scored.

One job per module: `source` opens a run folder and its dataroot, `scored` walks the
query times with each method's scored answer (the scorer's own deadline rule),
`boxes3d` turns `Boxes` into footprints and rotations, `recording` writes the Rerun
file, `bev` draws one BEV frame, `video` writes the MP4, `report_link` links them
from report.md.
"""
