# Configuration of openapi-python-client for the contract test (tests/api/contract.rs).
project_name_override: phenoplan-client
package_name_override: phenoplan_client
# The maps are SVG and PNG; the generator reads them as bytes.
content_type_overrides:
  image/svg+xml: application/octet-stream
  image/png: application/octet-stream
# No formatter run after generation (the test only imports the code).
post_hooks: []
