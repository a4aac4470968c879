"""relock package."""
