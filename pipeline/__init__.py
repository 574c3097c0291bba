"""MVV-IN pipeline."""
