"""globloc's browser tool, a thin viser shell over `localizer` (see `app.server`)."""
