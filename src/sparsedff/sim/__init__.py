"""The simulated tabletop: procedural objects, MuJoCo scenes, 4-camera RGBD rendering."""
