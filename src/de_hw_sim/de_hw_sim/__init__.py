"""de_hw_sim: see the package.xml description."""
