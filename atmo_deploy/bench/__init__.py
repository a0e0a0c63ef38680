"""atmo_deploy.bench."""
