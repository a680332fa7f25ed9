"""Browser panels: each module builds one part of a client's GUI and refreshes it from the studio."""
