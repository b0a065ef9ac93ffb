"""Reading nuScenes-format datasets (JSON tables, map expansion) without the devkit."""
