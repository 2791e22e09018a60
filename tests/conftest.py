import sys
from pathlib import Path

# Helpers shared by test modules (probe data, hand-built critics) live in tests/helpers.py.
sys.path.insert(0, str(Path(__file__).parent))
