"""Training entry points: in-process on gymnasium (`trainer gym`), offline from bags (`trainer bags`)."""
