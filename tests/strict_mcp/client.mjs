// The official TypeScript MCP SDK as a strict second client: it checks every structuredContent
// against the tool's declared outputSchema. Usage: node client.mjs <command> [args...]
// Prints one JSON line: the tools' names and, per call, what the client made of the result.
import { Client } from "@modelcontextprotocol/sdk/client/index.js";
import { StdioClientTransport } from "@modelcontextprotocol/sdk/client/stdio.js";

const [command, ...args] = process.argv.slice(2);
const transport = new StdioClientTransport({ command, args, env: process.env, stderr: "inherit" });
const client = new Client({ name: "strict-client", version: "1.0.0" });
await client.connect(transport);
const tools = (await client.listTools()).tools.map((t) => t.name);
const calls = [
  ["observe", { cameras: ["overhead"] }],
  ["lift", { height_m: 9 }],
  ["execute_grasp", { grasp_id: "grasp-nope-1" }],
  ["teleport", {}],
];
const results = [];
for (const [name, input] of calls) {
  try {
    const result = await client.callTool({ name, arguments: input });
    results.push({ name, isError: result.isError ?? false, structured: result.structuredContent ?? null, text: result.content?.[0]?.text ?? null });
  } catch (error) {
    results.push({ name, thrown: String(error?.message ?? error) });
  }
}
await client.close();
console.log(JSON.stringify({ tools, results }));
