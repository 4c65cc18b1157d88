"""Tests of cotrans/: the command line's shape, `cotrans ft` against `cotrans emulate-ft`, the installed wheel."""
