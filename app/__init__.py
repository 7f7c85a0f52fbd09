"""The browser application (viser). It lands with the live-app issue; only the entry point exists."""
