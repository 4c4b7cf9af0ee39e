// The API docs page (/api/v1/docs): Swagger UI on the server's generated OpenAPI document. The
// operator token goes in under "Authorize" (kept in this browser's storage) and every call can be
// tried. Nothing is fetched from outside this server: no validator badge, no remote configs.

/* global SwaggerUIBundle */
window.ui = SwaggerUIBundle({
  url: '/api/v1/openapi.json',
  dom_id: '#swagger-ui',
  deepLinking: true,
  persistAuthorization: true,
  tryItOutEnabled: true,
  displayRequestDuration: true,
  defaultModelsExpandDepth: 0,
  validatorUrl: null,
  queryConfigEnabled: false,
});
