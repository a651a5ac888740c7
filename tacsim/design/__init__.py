"""`tacsim design`: compare sensor designs virtually (variants of a spec measured with the project's own
mechanics and optics on one fixed, seeded probe set; a table, a Markdown report and plots)."""
