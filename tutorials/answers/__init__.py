"""Reference solutions of the tutorials' exercises (the notebooks check yours against them)."""
