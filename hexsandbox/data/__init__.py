"""Files the package reads at run time: the robot geometry (``pp-hexapod.json``) and the
hand-made maps (``maps/``)."""
