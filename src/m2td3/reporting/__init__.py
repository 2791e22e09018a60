"""Paper-style tables and figures from run folders (seed Tables 1/7, Figures 2-7)."""
