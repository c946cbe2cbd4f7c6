"""Safe driving tasks (highway-env, MetaDrive); registers nothing yet."""
