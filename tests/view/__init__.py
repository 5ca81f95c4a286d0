"""The view (docs/view.md): recordings read back, the live queue, the web viewer in Chromium."""
