"""The click command tree and the one error boundary. Only this package imports click."""
