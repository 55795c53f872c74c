"""Ray-cast rendering of the simulated station for OpenCV pinhole cameras."""
