"""de_self_sensing: see the package.xml description."""
