"""The `pgm` command line (demo, simulate, fit, render); entry point `cli.main.main`."""
