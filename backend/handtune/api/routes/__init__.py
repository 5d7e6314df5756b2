"""One router per resource. ``live`` and ``viewer`` (the live services) are optional."""
