"""The Zenoh endpoint (`serve`): receive, validate, store and acknowledge; SQL and admin."""
