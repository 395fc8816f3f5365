"""Reading nuScenes-layout dataroots: tables, frames, ground truth, trajectories."""
