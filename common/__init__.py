"""What every layer shares and the command line sits on: `errors` (the `UserError` family),
`kinds` (config value kinds) and `files` (atomic writes). Imports nothing of the project."""
