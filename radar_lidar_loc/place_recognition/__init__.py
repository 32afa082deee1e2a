"""place_recognition."""
