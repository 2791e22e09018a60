import sys
from pathlib import Path

# Test modules share small helpers (probe data, hand-built critics) by importing each other.
sys.path.insert(0, str(Path(__file__).parent))
