"""What every layer shares and the command line sits on: `errors` (the `UserError` family). Imports
nothing of the project."""
