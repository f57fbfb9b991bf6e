"""Puts ``wirelib.py`` (the shared helpers of these tests) beside this file on ``sys.path``."""
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
