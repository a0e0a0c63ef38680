"""atmo_deploy.runtime."""
