"""The procedurally generated driving world written in the nuScenes layout."""
