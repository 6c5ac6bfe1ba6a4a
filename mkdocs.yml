site_name: magbias
site_description: Ground-segment service for satellite magnetometer bias estimation
docs_dir: docs
theme:
  name: mkdocs
# A warning fails the build: a broken link, an unknown anchor, a page missing from the nav.
strict: true
validation:
  nav:
    omitted_files: warn
    not_found: warn
    absolute_links: warn
  links:
    not_found: warn
    anchors: warn
    absolute_links: warn
    unrecognized_links: warn
markdown_extensions:
  - toc:
      permalink: true
  - tables
  - fenced_code
nav:
  - Overview: index.md
  - Methods: methods.md
  - Method derivations: methods_derivations.md
  - Telemetry format: telemetry.md
  - Data formats: formats.md
  - Operator loop: operator-loop.md
  - HTTP reference: http.md
  - Command line: cli.md
  - Configuration: configuration.md
  - Operations: operations.md
  - Development: development.md
