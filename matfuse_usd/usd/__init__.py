"""USD side: schema, request reading, material writing. Never imported by the model."""
