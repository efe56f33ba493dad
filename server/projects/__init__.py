"""Projects, annotators and sign-in."""
