"""Active query selection measured through the service: ``recouple bench label-efficiency``."""
