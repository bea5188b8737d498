"""Parameter files, launch-free bringup, recorder and analysis commands."""
