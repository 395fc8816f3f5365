"""One module per service of the streaming benchmark."""
