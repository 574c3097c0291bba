"""Evaluation: SAVN's protocol (success, SPL, L >= 5), reference agents, the report."""
