"""de_controllers: see the package.xml description."""
