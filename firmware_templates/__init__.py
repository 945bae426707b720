"""Jinja2 firmware templates, shipped as package data (shapegen.firmware_templates)."""
