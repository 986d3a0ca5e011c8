"""One module per ``trackcmp`` sub-command; each defines ``register(app)`` and imports heavy modules lazily."""
