"""highway-env integration for mplib."""
