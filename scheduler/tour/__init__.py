"""Tours as code: site and tour schema, YAML loader, calendar, compiler and checks."""
