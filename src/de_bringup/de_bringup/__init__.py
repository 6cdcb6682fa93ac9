"""de_bringup: see the package.xml description."""
