"""Independent implementations the engines are tested against (importable by the tests)."""
