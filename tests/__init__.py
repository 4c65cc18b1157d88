"""The tests, one folder per package they prove (docs/architecture.md, Tests); helpers in tests.support."""
