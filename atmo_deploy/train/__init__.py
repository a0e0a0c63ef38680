"""atmo_deploy.train."""
