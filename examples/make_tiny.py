"""Regenerate ``examples/tiny/``: a 6-capture synthetic campaign (see phenofuse.examples).

Run: ``.venv/bin/python examples/make_tiny.py``
"""

from pathlib import Path

from phenofuse.examples import tiny_campaign

if __name__ == "__main__":
    path = tiny_campaign(Path(__file__).parent / "tiny", n_captures=6, n_plots=3, seed=0)
    print(f"wrote {path}")
