"""``amber view``: a live Foxglove view (foxglove-sdk WebSocket server), robot model and layout."""
