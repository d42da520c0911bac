"""Dense verification of the desired and tracked motion against every safety check."""
