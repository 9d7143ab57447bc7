"""RGB-D frames, sources, the landmark detector and the face fitter."""
