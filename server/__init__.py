"""ReCouPLe Studio's annotation service: FastAPI app, SQL storage, video rendering."""
