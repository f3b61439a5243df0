"""The fuzz tests share ``hang.py``; pytest's importlib mode does not put this folder on
``sys.path`` by itself."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
