"""What a person looks at: figures drawn from runs."""
