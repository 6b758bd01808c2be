# Configuration of openapi-python-client for the contract test (tests/api/contract.rs).
project_name_override: phenoplan-client
package_name_override: phenoplan_client
# The map is SVG; the generator reads it as bytes.
content_type_overrides:
  image/svg+xml: application/octet-stream
# No formatter run after generation (the test only imports the code).
post_hooks: []
