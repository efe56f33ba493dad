"""Persistence shared by the API and the worker; imports no FastAPI."""
