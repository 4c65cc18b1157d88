"""Test oracles: other statements of the control law, which the production law is tested against."""
