"""The operator side: the Textual console and publishing."""
