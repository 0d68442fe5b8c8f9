"""Thesis experiments: `python -m experiments.<name> [--quick] [--out DIR]`; see `reproduce`."""
